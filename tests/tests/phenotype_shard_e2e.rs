//! Sharded phenotyping through the real binary: three generated rows (the seeded row
//! generator of the phenotype tests, `server/cutpose-core/tests/common/row.rs`, at three
//! seeds, two stops each; one with a post-harvest run; plot weights for all) phenotyped
//! with `--rows` in one run, and as two shards — one killed after its first row and
//! re-run — then `phenotype merge`: every row's outputs and the summary over the rows equal
//! the unsharded run's (CSV bytes, JSON numbers to 1e-12).

mod common;

#[path = "../../server/cutpose-core/tests/common/row.rs"]
mod row;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{assert_json_close, binary, fresh_dir, root, run_cli};
use cutpose::shard::Shard;
use image::{ImageBuffer, Luma};
use row::{RowRun, RowSpec};

/// Row names: `row1` and `row3` hash to shard 0 of 2, `row2` to shard 1.
const ROWS: [&str; 3] = ["row1", "row2", "row3"];

fn write_run(dir: &Path, spec: &RowSpec, run: &RowRun) {
    std::fs::create_dir_all(dir).expect("dir");
    for img in &run.images {
        let stem = img.stem();
        img.rgb.save(dir.join(format!("{stem}.png"))).expect("rgb");
        let depth: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_raw(spec.width, spec.height, img.depth_mm.clone()).expect("depth size");
        depth.save(dir.join(format!("{stem}_depth.png"))).expect("depth");
    }
    let c = run.camera;
    let camera =
        serde_json::json!({"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "depth_scale": c.depth_scale});
    std::fs::write(dir.join("camera.json"), camera.to_string()).expect("camera");
}

/// The field (`pre/<row>`), the post-harvest runs (`post/row2` only) and `weights.csv`
/// (`row,plot,weight`: a sphere of 1 g/cm³ at the plot's mean radius); the true fruit count.
fn field(dir: &Path) -> usize {
    let mut weights = String::from("row,plot,weight\n");
    let mut fruit = 0;
    for (i, name) in ROWS.iter().enumerate() {
        let k = i as f64;
        let spec = RowSpec {
            seed: 10 + i as u64,
            stops: 2,
            ribbons_mm: [200.0, 520.0],
            trusses_per_plot: 1,
            plot_radius_mm: [27.0 + k, 31.0 + k, 35.0 + k],
            ..RowSpec::default()
        };
        let world = spec.world();
        fruit += world.fruit.len();
        write_run(&dir.join("pre").join(name), &spec, &spec.render(&world, false, 20 + i as u64));
        if *name == "row2" {
            let post = RowSpec { start_mm: 30.0, ..spec.clone() };
            write_run(&dir.join("post").join(name), &post, &post.render(&world, true, 30));
        }
        for (p, r) in spec.plot_radius_mm.iter().enumerate() {
            weights += &format!("{name},{p},{:.1}\n", 4.0 / 3.0 * std::f64::consts::PI * (r / 10.0).powi(3));
        }
    }
    std::fs::create_dir_all(dir.join("post")).expect("post");
    std::fs::write(dir.join("weights.csv"), weights).expect("weights");
    fruit
}

fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{}/{name}: {e}", dir.display()))
}

fn json(dir: &Path, name: &str) -> serde_json::Value {
    serde_json::from_str(&read(dir, name)).expect("json")
}

/// A journal's lines, by key (pass 1 journals images in the order they are decoded).
fn journal(dir: &Path, name: &str) -> Vec<serde_json::Value> {
    let mut rows: Vec<serde_json::Value> =
        read(dir, name).lines().map(|l| serde_json::from_str(l).expect("whole lines")).collect();
    rows.sort_by_key(serde_json::Value::to_string);
    rows
}

/// A row's `metrics.json` without the invocation's timing.
fn row_metrics(dir: &Path) -> serde_json::Value {
    let mut m = json(dir, "metrics.json");
    let obj = m.as_object_mut().expect("object");
    obj.remove("elapsed_s");
    obj.remove("images_per_s");
    m
}

/// `phenotype --rows` over the field in `dir` (run there), into `out`.
fn phenotype_args(dir: &Path, out: &Path, shard: Option<&str>) -> Vec<String> {
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let mut args: Vec<String> = ["--log", "warn", "phenotype", "--rows"].map(String::from).to_vec();
    args.extend([s(&dir.join("pre")), "--out".into(), s(out), "--models".into(), s(&root().join("models"))]);
    args.extend(["--post", "post", "--weights", "weights.csv"].map(String::from));
    args.extend(shard.map(|sh| ["--shard".to_string(), sh.to_string()]).into_iter().flatten());
    args
}

fn run(dir: &Path, out: &Path, shard: Option<&str>) -> (i32, String, String) {
    let args = phenotype_args(dir, out, shard);
    run_cli(&args.iter().map(String::as_str).collect::<Vec<_>>(), dir)
}

/// Runs shard 0/2 and kills it once its first row (`row1`) is complete, then tears the
/// journal of the row it had begun (`row3`) as a kill mid-write would.
fn kill_after_first_row(dir: &Path, out: &Path) {
    let mut child = Command::new(binary())
        .args(phenotype_args(dir, out, Some("0/2")))
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawns");
    let deadline = Instant::now() + Duration::from_secs(300);
    while !out.join("row1/metrics.json").is_file() {
        assert!(Instant::now() < deadline, "shard 0/2 did not finish its first row");
        assert!(child.try_wait().expect("try_wait").is_none(), "shard 0/2 ended before it was killed");
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(!out.join("row3/metrics.json").exists(), "killed before its second row was done");
    if out.join("row3").is_dir() {
        let mut j = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(out.join("row3/images.jsonl"))
            .expect("journal");
        std::io::Write::write_all(&mut j, b"{\"image\": \"2019").expect("torn line");
    }
}

#[test]
fn two_shards_merged_equal_one_unsharded_run() {
    let dir = fresh_dir("pheno-shard");
    let true_fruit = field(&dir);
    for (name, index) in ROWS.iter().zip([0, 1, 0]) {
        assert!(Shard { index, count: 2 }.holds(name), "{name} is in shard {index}/2");
    }
    let whole = dir.join("whole");
    let (code, stdout, err) = run(&dir, &whole, None);
    assert_eq!(code, 0, "{stdout}{err}");
    assert!(err.contains("row1: no post-harvest row"), "{err}");
    let summary = json(&whole, "field.json");
    // Known answers: three rows of three plots, every fruit found once, radius against weight.
    assert_eq!(summary["rows"], 3, "{summary}");
    assert_eq!(summary["plots"], 9, "{summary}");
    assert_eq!(summary["fruit"], true_fruit, "{summary}");
    // With a post-harvest run a plot's radius is that of its harvested fruit: row2's plot 1
    // (its one truss kept) has none, so 8 of the 9 plots pair a radius with a weight.
    assert_eq!(summary["radius_vs_weight"]["n"], 8, "{summary}");
    assert!(summary["radius_vs_weight"]["r"].as_f64().expect("r") > 0.9, "{summary}");
    // One truss a plot; row2's trusses of plots 0 and 2 are harvested.
    assert_eq!(summary["trusses"], 9, "{summary}");
    assert_eq!(summary["harvest"]["harvested_trusses"], 2, "{summary}");
    assert_eq!(read(&whole, "plots.csv").lines().count(), 10);

    let shards = [dir.join("shard0"), dir.join("shard1")];
    kill_after_first_row(&dir, &shards[0]);
    let (code, stdout, err) = run(&dir, &shards[1], Some("1/2"));
    assert_eq!(code, 0, "{stdout}{err}");
    let merged = dir.join("merged");
    let mut merge = vec!["phenotype", "merge"];
    merge.extend(shards.iter().map(|p| p.to_str().expect("utf-8")));
    merge.extend(["--out", merged.to_str().expect("utf-8")]);
    // The killed shard is not complete yet: merge says so and writes nothing.
    let (code, _, err) = run_cli(&merge, &dir);
    assert_ne!(code, 0);
    assert!(err.contains("shard 0/2") && err.contains("incomplete"), "{err}");
    assert!(!merged.exists());
    // Re-run, it skips the complete row and resumes the other.
    let (code, stdout, err) = run(&dir, &shards[0], Some("0/2"));
    assert_eq!(code, 0, "{stdout}{err}");
    assert!(stdout.contains("field: 2 rows (1 already done)"), "{stdout}");
    assert!(!stdout.contains("row1:"), "row1 was not redone: {stdout}");

    let (code, stdout, err) = run_cli(&merge, &dir);
    assert_eq!(code, 0, "{stdout}{err}");
    assert!(stdout.contains("merged 2 shards: 3 rows"), "{stdout}");
    for name in ["rows.csv", "plots.csv"] {
        assert_eq!(read(&merged, name), read(&whole, name), "{name}");
    }
    assert_json_close(&json(&merged, "field.json"), &summary, "field.json");
    for row in ROWS {
        let (a, b) = (merged.join(row), whole.join(row));
        for name in ["fruits.csv", "trusses.csv", "plots.csv", "registration.csv"] {
            assert_eq!(read(&a, name), read(&b, name), "{row}/{name}");
        }
        for name in ["images.jsonl", "columns.jsonl"] {
            assert_eq!(journal(&a, name), journal(&b, name), "{row}/{name}");
        }
        assert_json_close(&row_metrics(&a), &row_metrics(&b), &format!("{row}/metrics.json"));
        assert_eq!(
            std::fs::read(a.join("row.png")).ok(),
            std::fs::read(b.join("row.png")).ok(),
            "{row}/row.png"
        );
    }
    assert!(merged.join("row2/post/images.jsonl").is_file(), "the post-harvest run is merged too");
}

#[test]
fn phenotype_shard_flags_are_checked() {
    let dir = fresh_dir("pheno-shard-flags");
    let (code, _, err) = run_cli(&["phenotype", "examples/row", "--shard", "0/2"], &root());
    assert_eq!(code, 2, "--shard needs --rows: {err}");
    assert!(err.contains("--rows"), "{err}");
    let out = dir.join("out");
    let o = out.to_str().expect("utf-8");
    let (code, _, err) = run_cli(&["phenotype", "--rows", "examples/row", "--out", o], &root());
    assert_ne!(code, 0);
    assert!(err.contains("no row folders"), "{err}");
    // A row that fails is named; the command fails and writes no summary.
    let field = dir.join("field");
    std::fs::create_dir_all(field.join("empty-row")).expect("dir");
    let (code, _, err) =
        run_cli(&["phenotype", "--rows", field.to_str().expect("utf-8"), "--out", o], &root());
    assert_ne!(code, 0);
    assert!(err.contains("empty-row: failed") && err.contains("1 of 1 rows failed (empty-row)"), "{err}");
    assert!(!out.join("field.json").exists());
    let (code, _, err) = run_cli(&["phenotype", "merge", "examples", "--out", o], &root());
    assert_ne!(code, 0);
    assert!(err.contains("not a shard's output"), "{err}");
}
